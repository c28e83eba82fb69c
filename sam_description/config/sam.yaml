# SAM physical constants: the one place every node reads them from (docs/design.md §5).
#
# Every leaf is {value, unit, source}. `source` is the seed paper, a datasheet, a public model,
# or "assumption: <why this value>". Frames: `hook` (A, gravity aligned, z up), `platform`
# (C, geometric centre, z up), `arm_base` (D, the LWR base, z pointing down into the arm).
# The URDFs in ../urdf are generated from this file: `python -m sam_description.urdf --write`.

format_version: 1

cable:
  length_min: {value: 0.5, unit: m, source: "seed paper §V: cable length range 0.5-1.3 m"}
  length_max: {value: 1.3, unit: m, source: "seed paper §V: cable length range 0.5-1.3 m"}
  max_rate: {value: 0.25, unit: m/s,
             source: "assumption: below the RE50 + 343/8 gear + 20 mm spool no-load limit (~0.28 m/s)"}

winch:
  gear_ratio: {value: 42.875, unit: "-", source: "seed paper / maxon planetary gearhead GP 52 C, 343/8"}
  encoder_counts_per_turn: {value: 500, unit: counts/turn, source: "seed paper / maxon HEDL 9140 datasheet"}
  increments_per_turn: {value: 2000, unit: inc/turn,
                        source: "EPOS4 quadrature decoding: 4 x 500 counts (EPOS4 firmware specification)"}
  spool_radius: {value: 0.02, unit: m, source: "assumption: 40 mm drum, cable wound in one layer"}
  length_ref: {value: 0.5, unit: m,
               source: "assumption: homing at the short-end optical sensor sets 0 inc = 0.5 m"}
  direction: {value: [1, 1, 1], unit: "-", source: "assumption: positive increments pay out cable"}
  motor_max_speed: {value: 6000.0, unit: rpm, source: "maxon RE50 200 W datasheet: max permissible speed 5950 rpm (rounded)"}
  motor_max_acceleration: {value: 20000.0, unit: rpm/s, source: "assumption: EPOS4 profile acceleration used on SAM"}
  motor_torque_constant: {value: 0.0385, unit: N m/A, source: "maxon RE50 24 V datasheet, 38.5 mN m/A"}
  nominal_current: {value: 5.0, unit: A, source: "EPOS4 Compact 50/5: 5 A continuous"}
  max_current: {value: 15.0, unit: A, source: "EPOS4 Compact 50/5: 15 A peak"}
  following_error_window: {value: 2000, unit: inc, source: "EPOS4 firmware default of 0x6065"}
  limit_sensor_margin: {value: 0.005, unit: m,
                        source: "assumption: optical sensors trip 5 mm beyond the commanded range [0.5, 1.3] m: a backstop the clamped commands never reach"}

can:
  bitrate: {value: 1000000, unit: bit/s, source: "seed paper: CAN 1 Mbit/s"}
  node_ids: {value: [1, 2, 3], unit: "-", source: "assumption: EPOS4 DIP switch ids 1..3, winch i = node i"}
  max_bus_load: {value: 0.8, unit: "-", source: "assumption: keep 20 % headroom for SDO/EMCY/NMT traffic"}

admittance:
  mass: {value: [0.8, 0.8, 0.8], unit: kg, source: "seed paper §IV-D: M_adm = 0.8 I"}
  damping: {value: [1.6, 1.6, 1.6], unit: N s/m, source: "seed paper §IV-D: D_adm = 1.6 I"}

platform:
  mass: {value: 25.0, unit: kg, source: "assumption: frame, three winches, batteries and electronics"}
  size: {value: [0.8, 0.8, 0.25], unit: m, source: "assumption: box enclosing the platform (inertia only)"}
  # Cable attachment points a_i on the platform, in `platform` (C); winch i <-> a_i.
  attachment_radius: {value: 0.30, unit: m, source: "assumption: attachment points on a circle on the top face"}
  attachment_angles: {value: [90.0, 210.0, 330.0], unit: deg, source: "assumption: equilateral, winch 1 on +y"}
  attachment_height: {value: 0.125, unit: m, source: "assumption: top face, half the platform height"}
  # Arm mount D relative to C; the LWR hangs below the platform (base z axis points down).
  arm_mount_xyz: {value: [0.0, 0.0, -0.125], unit: m, source: "assumption: arm base on the bottom face centre"}
  arm_mount_rpy: {value: [3.141592653589793, 0.0, 0.0], unit: rad, source: "assumption: arm mounted upside down"}
  nominal_position: {value: [0.0, 0.0, -0.9], unit: m,
                     source: "assumption: platform centre 0.9 m below A, cables mid-range (0.83 m)"}
  workspace_min: {value: [-0.4, -0.4, -1.25], unit: m, source: "assumption: prismatic joint limits of the reduced model"}
  workspace_max: {value: [0.4, 0.4, -0.45], unit: m, source: "assumption: prismatic joint limits of the reduced model"}

crane:
  chain_length: {value: 2.0, unit: m, source: "assumption: chain l1 from the jib tip O to the hook A"}
  hook_mass: {value: 5.0, unit: kg, source: "assumption: crane hook m1"}
  crane_damping: {value: 20.0, unit: N m s/rad,
                  source: "assumption: viscous stand-in for the propeller oscillation damper, joint at O"}
  hook_damping: {value: 20.0, unit: N m s/rad,
                 source: "assumption: viscous stand-in for the propeller oscillation damper, joint at A"}

arm:
  # KUKA LWR 4. Kinematics, limits and box inertias: CentroEPiaggio/kuka-lwr lwr_description
  # (kuka_lwr.urdf.xacro); link masses: the same model's later revision (2.35 kg x 5, 1.1, 0.25).
  # Jubien et al. 2014 identify only grouped base parameters (not per-link), so per-link values are
  # the public model's; Gaz, Flacco & De Luca 2014 give the same kinematics.
  joint_names: {value: [lwr_joint_1, lwr_joint_2, lwr_joint_3, lwr_joint_4, lwr_joint_5, lwr_joint_6, lwr_joint_7],
                unit: "-", source: "docs/design.md §4"}
  # Offset of joint i+1 from joint i along the link's z axis (joint 1 from the arm base).
  joint_offsets: {value: [0.11, 0.2005, 0.20, 0.20, 0.20, 0.19, 0.078], unit: m,
                  source: "CentroEPiaggio lwr_description: shoulder 0.3105, upper arm 0.40, forearm 0.39, flange 0.078"}
  joint_axes: {value: [[0, 0, 1], [0, -1, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, 1]], unit: "-",
               source: "CentroEPiaggio lwr_description: axes z, -y, z, y, z, -y, z"}
  position_limit: {value: [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0], unit: deg,
                   source: "KUKA LWR 4 specification via lwr_description (symmetric +-)"}
  velocity_limit: {value: [110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0], unit: deg/s,
                   source: "KUKA LWR 4 specification via lwr_description"}
  torque_limit: {value: [176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0], unit: N m,
                 source: "KUKA LWR 4 specification via lwr_description"}
  base_mass: {value: 2.0, unit: kg, source: "CentroEPiaggio lwr_description base_link"}
  link_masses: {value: [2.35, 2.35, 2.35, 2.35, 2.35, 1.1, 0.25], unit: kg, source: "lwr_description (later revision), docs/design.md §5"}
  link_coms: {value: [[0, -0.06, 0.13], [0, 0.06, 0.07], [0, 0.06, 0.13], [0, -0.06, 0.07],
                      [0, 0, 0.124], [0, 0, 0.0625], [0, 0, 0.0]], unit: m,
              source: "CentroEPiaggio lwr_description link inertial origins"}
  link_boxes: {value: [[0.12, 0.06, 0.26], [0.12, 0.06, 0.26], [0.12, 0.06, 0.26], [0.12, 0.06, 0.26],
                       [0.12, 0.06, 0.248], [0.125, 0.125, 0.125], [0.08, 0.08, 0.05]], unit: m,
               source: "lwr_description cuboid_inertia_def (link 7: assumption, its 1 m cube is a placeholder)"}
  armature: {value: [0.2, 0.2, 0.1, 0.1, 0.05, 0.02, 0.02], unit: kg m^2,
             source: "assumption: reflected rotor inertia; keeps the light wrist well conditioned (docs/design.md §7)"}
  tool_mass: {value: 0.5, unit: kg, source: "assumption: gripper"}
  tool_com: {value: [0.0, 0.0, 0.05], unit: m, source: "assumption: gripper COM on the flange axis"}
  tool_length: {value: 0.10, unit: m, source: "assumption: TCP (frame ee) 10 cm beyond the flange"}
  home_position: {value: [0.0, -0.45, 0.0, -1.7, 0.0, -1.3, 0.0], unit: rad,
                  source: "assumption: elbow and wrist bent (away from singularities), tool pointing down; chosen so that at platform.nominal_position the system COM is 0.2 mm from the hook axis and the TCP 0.69 m from the shoulder (reach 0.968 m)"}

gravity: {value: 9.81, unit: m/s^2, source: "standard gravity"}
