"""The applications on top: the simulation builder and runner, the command line, the wire, the
benchmarks, auto-resolution, registration and personalisation."""
