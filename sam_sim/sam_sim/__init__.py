"""SAM lightweight simulator: suspended double pendulum, arm dynamics and emulated EPOS4 drives on a CAN bus.

Modules (imported on demand, so ``import sam_sim.epos4`` does not load Pinocchio or rclpy):

- :mod:`sam_sim.physics` — the physics core (``SamPhysics``), no ROS;
- :mod:`sam_sim.winches` — the ``WinchBackend`` protocol, frozen / ideal winches, the EPOS4 bank;
- :mod:`sam_sim.simulator` — command latch, LWR-like hold, scheduled disturbances;
- :mod:`sam_sim.node` — the ``sam-sim`` ROS 2 node;
- :mod:`sam_sim.closed_loop` — physics + WBC + admittance + driver + drives in one process;
- :mod:`sam_sim.scenarios` — EE moves, the paper's experiment 1, metrics;
- :mod:`sam_sim.epos4` — the emulated maxon EPOS4 drives;
- :mod:`sam_sim.soak` — soak run of hub + sim + driver in separate processes (``python -m sam_sim.soak``).
"""
