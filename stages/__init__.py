"""The stages of DriveVer, one module each: what `drivever NAME` runs and what the benchmark chains.

A stage module `stages/<name>.py` holds
- one frozen options dataclass, every field declared with `stages.flags.flag(default, help)` (or `nested(...)`
  for a library dataclass such as `DatasetConfig` or `Parallel`, whose defaults stay its own): the only home of
  the stage's defaults. The `drivever` parser and the benchmark's recorded command are generated from it;
- `run(options)`: the stage, returning its result (what Python callers and the benchmark use). Heavy imports
  (torch, onnxruntime, shapely...) go inside `run`, so `drivever --help` stays fast;
- optionally `main(options) -> int`: `run`, then what the command prints, and its exit status;
- `STAGE = Stage("name", Options, run, main)`, mounted by drivever/cli.py.

Library layers (scenes, scoring, runtime, parallel, navsim_import, ...) import no stage; stages import them.
"""
