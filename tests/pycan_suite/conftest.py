"""The vendored python-can files are imported by test_back2back.py, not collected themselves: collected,
back2back_test.py would run python-can's suite on python-can's own virtual bus, which is not ours to test."""

collect_ignore = ["back2back_test.py", "config.py"]


def pytest_configure(config):
    # back2back_test.py marks two tests with pytest-timeout's marker; without that plugin (not a
    # dependency here) --strict-markers would refuse the module at import
    config.addinivalue_line("markers", "timeout(seconds): pytest-timeout's marker, used by python-can's suite")
