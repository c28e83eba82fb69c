# SAM node parameters for the real robot: three EPOS4 on SocketCAN can0 at 1 Mbit/s, the LWR 4 behind
# its own interface (publishing /sam/arm/joint_states, taking /sam/arm/effort_command).
#   sudo ip link set can0 up type can bitrate 1000000
#   <entry point> --ros-args --params-file sam_description/config/robot.params.yaml
/sam/sam_winch_driver:
  ros__parameters:
    interface: socketcan
    channel: can0
    bitrate: 1000000
    node_ids: [1, 2, 3]
    sync_period_s: 0.002        # 500 Hz: 39.5 % bus load (1 kHz: 78.8 %, just under the 80 % budget)
    auto_enable: false          # enable explicitly: call /sam/sam_winch_driver/enable once the arm is up
    realtime_priority: 80       # SCHED_FIFO for the SYNC thread (needs CAP_SYS_NICE or an rtprio limit)
    cpu_affinity: [1]           # every thread of the driver on one CPU (ideally one kept free: isolcpus=1)
    cpu_dma_latency_us: 0       # CPUs poll instead of halting while the driver runs (write access to
                                # /dev/cpu_dma_latency); on the test VM these two halve the CPU per
                                # cycle and cut late SYNCs ~5x (bench/bench_driver.py)
/sam/sam_admittance:
  ros__parameters:
    rate_hz: 500.0
    winches_enabled: true
/sam/sam_wbc:
  ros__parameters:
    rate_hz: 500.0
    trigger: joint_state        # one step per arm state: the arm interface's cycle, which must be rate_hz
    com_task_enabled: true
