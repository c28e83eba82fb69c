# SAM node parameters for the simulator deployment (what `make demo` runs), one file for every node:
#   <entry point> --ros-args --params-file sam_description/config/sim.params.yaml
# Start sam-can-hub first (it serves ws://127.0.0.1:54701/). Control rate 500 Hz: see the README,
# "Known limits" (the whole graph at 1 kHz does not fit a 2-core machine; CAN load 39.5 % at 500 Hz).
# make demo also runs every process under SCHED_FIFO 20 where permitted: add
# `-p realtime_priority:=20` to each node (sam-can-hub --realtime-priority 20; the driver also
# process_realtime_priority:=20) to do the same by hand; it needs root or CAP_SYS_NICE.
/sam/sam_sim:
  ros__parameters:
    mode: real_time
    rate_hz: 500.0
    winches: epos4
    can_interface: remote
    can_channel: "ws://127.0.0.1:54701/"
/sam/sam_winch_driver:
  ros__parameters:
    interface: remote
    channel: "ws://127.0.0.1:54701/"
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
