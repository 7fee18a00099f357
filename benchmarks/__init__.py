"""The bench's benchmarks (`python -m benchmarks [NAME ...] [--smoke]`): figures, peers side by side."""

#: benchmark name -> module, in the order they run (the issue's order)
BENCHMARKS = {"realtime": "realtime", "plant_speed": "plant_speed", "lockstep": "lockstep",
              "logging": "log_throughput", "replay": "replay_timing", "decode": "decode",
              "suite_throughput": "suite_throughput", "transports": "transports"}
MODULES = tuple(BENCHMARKS.values())
