# Simulator ground truth (not available on the real robot). Frame: `world` (crane jib tip O, z up).
std_msgs/Header header

geometry_msgs/Pose platform_pose     # platform centre C and orientation [m, quaternion]
geometry_msgs/Point hook_position    # suspension point A [m]
geometry_msgs/Pose ee_pose           # end effector [m, quaternion]
float64[2] crane_angles              # roll, pitch of the chain at O [rad]
float64[2] hook_angles               # roll, pitch of the platform about A [rad]
float64 platform_tilt                # angle between platform z and world z [rad]
geometry_msgs/Point com              # system COM (platform + arm + payload) [m]
geometry_msgs/Vector3 com_offset_hook # COM relative to A, gravity aligned [m]
float64[3] cable_lengths             # actual cable lengths from the drive positions [m]
geometry_msgs/Vector3 platform_translation # x_p from rigging FK of the actual lengths, in the platform frame [m]
float64 energy                       # total mechanical energy (kinetic + potential) [J]
