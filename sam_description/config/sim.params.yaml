# SAM node parameters for the simulator deployment (what `make demo` runs), one file for every node:
#   <entry point> --ros-args --params-file sam_description/config/sim.params.yaml
# The emulated drives and the driver share a CAN bus over UDP multicast on this host (python-can's
# udp_multicast, group and port 239.74.163.2:43113; no broker process). Control rate 500 Hz: see
# the README, "Known limits". make demo also runs every process under SCHED_FIFO 20 where
# permitted: add `-p realtime_priority:=20` to each node (the driver also
# process_realtime_priority:=20) to do the same by hand; it needs root or CAP_SYS_NICE.
/sam/sam_sim:
  ros__parameters:
    mode: real_time
    rate_hz: 500.0
    winches: epos4
    can_interface: udp_multicast
    can_channel: "239.74.163.2:43113"
/sam/sam_winch_driver:
  ros__parameters:
    interface: udp_multicast
    channel: "239.74.163.2:43113"
    sync_period_s: 0.002
    auto_enable: true
/sam/sam_admittance:
  ros__parameters:
    rate_hz: 500.0
    winches_enabled: true
/sam/sam_wbc:
  ros__parameters:
    rate_hz: 500.0
    trigger: joint_state        # one step per simulator state (phase-locked to the plant)
    com_task_enabled: true
