"""SAM lightweight simulator: suspended double pendulum, arm dynamics and emulated EPOS4 drives on a CAN bus.

Modules (imported on demand, so ``import sam_sim.epos4`` does not load Pinocchio or rclpy):

- :mod:`sam_sim.physics` — the physics core (``SamPhysics``), no ROS;
- :mod:`sam_sim.winches` — the ``WinchBackend`` protocol, frozen / ideal winches, the EPOS4 bank;
- :mod:`sam_sim.simulator` — command latch, LWR-like hold, scheduled disturbances;
- :mod:`sam_sim.node` — the ``sam-sim`` ROS 2 node;
- :mod:`sam_sim.epos4` — the emulated maxon EPOS4 drives.

The whole loop in one process (``sam_bringup.closed_loop``) and the soak of the CAN path in
separate processes (``sam_bringup.soak``) are in ``sam_bringup``, the system layer.
"""
