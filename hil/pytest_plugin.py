"""pytest plugin (entry point `pytest11`): the `hil_bench` fixture. Being built this session."""
