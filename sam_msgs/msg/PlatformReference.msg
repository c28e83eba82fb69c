# Admittance reference of the platform centre C relative to the hook A, in frame `hook`
# (gravity aligned, z up; z < 0 because the platform hangs below A).
# Published by sam-admittance; the WBC uses it as the platform state x_p (DESIGN §7).
std_msgs/Header header

geometry_msgs/Vector3 position      # x_p^des [m]
geometry_msgs/Vector3 velocity      # xdot_p^des [m/s]
geometry_msgs/Vector3 acceleration  # xddot_p^des [m/s^2]

# True when the reference was limited (cable range or velocity) and is the reachable one,
# not the integrated admittance state.
bool clamped
