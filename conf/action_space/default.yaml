# Kinematic action vocabulary (KiGRAS-style): acceleration x yaw rate per 0.5 s step.
# One home: preprocessing labels with it (conf/preprocess.yaml) and the model decodes with it
# (conf/data/*.yaml -> model.action_space). Why these bins: results/kinematics.md.
_target_: drope_traj.kinematics.ActionSpace.from_grid
num_accel: 33
max_accel: 6.0           # m/s^2
accel_power: 2.0         # bins packed near 0: a_k = max * sign(u) |u|^power, u uniform in [-1, 1]
num_yaw_rate: 33
max_yaw_rate: 1.0        # rad/s (vehicles, cyclists)
yaw_rate_power: 2.0
vehicle: {accel_scale: 1.0, yaw_rate_scale: 1.0, min_speed: -.inf, max_speed: .inf}
pedestrian: {accel_scale: 0.5, yaw_rate_scale: 3.0, min_speed: 0.0, max_speed: .inf}   # turn fast, never walk backwards
cyclist: {accel_scale: 1.0, yaw_rate_scale: 1.0, min_speed: 0.0, max_speed: .inf}
dt: 0.5
substeps: 5              # 10 Hz integration grid (WOSAC's)
