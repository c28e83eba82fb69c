"""SAM system layer: runs the whole system, in one process or as a graph of processes.

Modules (imported on demand):

- :mod:`sam_bringup.closed_loop` — physics + WBC + admittance + driver + emulated drives in one
  process, without ROS (``ClosedLoop``);
- :mod:`sam_bringup.scenarios` — EE moves, the paper's experiment 1, metrics;
- :mod:`sam_bringup.graph` — the closed loop as separate processes (``Graph``, ``Monitor``,
  ``RunConfig``, ``start_closed_loop``; ``sam-graph``);
- :mod:`sam_bringup.demo` — ``make demo`` (``sam-demo``);
- :mod:`sam_bringup.soak` — hub + sim + driver in separate processes under commanded motion
  (``sam-soak``);
- :mod:`sam_bringup.sim_samples` — the simulated experiment-1 sample bags (``sam-sim-samples``).
"""
