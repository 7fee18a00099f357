"""python-can's own back-to-back suite, vendored, run on the buses the bench offers."""
