"""The tools a person runs, on top of every service: the `beamlock` CLI, the client helpers,
the benchmark and its plots, the speed figures, and the in-process runner."""
