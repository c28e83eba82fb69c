# Internal state of the whole-body controller at one control step. Frame: `hook`.
std_msgs/Header header

geometry_msgs/Pose ee_pose          # measured EE pose [m, quaternion]
geometry_msgs/Pose ee_target        # commanded EE pose [m, quaternion]
float64[6] ee_error                 # task-1 error p_1: position [m] (x y z), orientation [rad] (rotation vector)
geometry_msgs/Vector3 com           # system centre of mass [m]
geometry_msgs/Vector3 com_target    # COM target [m] (x = y = 0: under the hook)
geometry_msgs/Vector3 com_error     # task-2 error p_2 [m]
geometry_msgs/Vector3 platform_position  # platform state used in the model (x_p^des) [m]
float64[6] ee_force                 # task-1 force F_1: force [N], torque [N m]
float64[3] com_force                # task-2 force F_2 [N]
float64 elbow_force                 # task-3 generalized force F_3 [N m]
float64[3] platform_force           # tau_p sent to the admittance [N]
float64[7] arm_torque               # commanded joint torques tau_m [N m]
float64 sigma_min                   # smallest singular value of the extended Jacobian J_bar [-]
float64 compute_time                # wall time of the control-law step [s]
bool holding                        # true while holding a pose (start-up, ~/hold, stale input)
string[] tasks_enabled              # names of the enabled tasks, in priority order
