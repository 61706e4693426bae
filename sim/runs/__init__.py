"""Scripted runs and sweeps: a scenario + controller + overrides + seed, executed headless in a
worker process (never in the live twin's thread), as fast as the CPU allows.

* :mod:`sim.runs.spec`: ``RunSpec`` and ``SweepSpec`` (validated like ``--set``: an unknown key
  or a bad value is refused naming the key, before any worker starts);
* :mod:`sim.runs.execute`: ``execute(spec)``, the function a worker runs: the scenario's JSON
  summary (exactly what ``cotwin run --json`` prints), status, cause, wall and sim time, versions;
* :mod:`sim.runs.executor`: the ``Executor`` interface and its two implementations, a local
  process pool (pebble: a cancelled run's worker is terminated) and Ray;
* :mod:`sim.runs.summary`: a sweep's table (mean, min, max per figure; failures with causes).
"""
