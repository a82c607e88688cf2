# Ranges a BHR-6P-class robot (1.6 m, 45 kg, harmonic-drive position servos on an EtherCAT-style
# bus, six-axis ankle force/torque sensors, a MEMS IMU on the pelvis) plausibly has.  Each is
# drawn per world (and per link, joint, servo or axis where the key says so).
#
# Rubber soles on the lab floors, wood and concrete such robots are shown on: dry rubber on
# these is about 0.6 to 1.2; legged_gym and MuJoCo Playground draw their ground friction from a
# similar span.
friction: [0.6, 1.2]
# Torsional friction is a contact patch's radius in MuJoCo (its default 5 mm); a sole's rubber
# pads flatten by a few millimetres under load.
torsional_friction_m: [0.003, 0.008]
# A built robot's links weigh what their CAD says to within about 10 % (cables, fasteners,
# electronics boards the model leaves out); Playground's humanoid tasks use the same band.
mass_scale: [0.9, 1.1]
# The trunk carries the battery, the computer and the arms, whose placement moves its CoM by a
# couple of centimetres from the model.
trunk_com_offset_m: [-0.02, 0.02]
# Reflected rotor inertia follows the gear ratio squared times a rotor inertia known to a
# datasheet's tolerance; gearbox friction changes with temperature and wear.
armature_scale: [0.8, 1.2]
joint_damping_scale: [0.5, 1.5]
# Servo gains: a position loop's stiffness and damping as tuned per drive, +-20 %.
servo_kp_scale: [0.8, 1.2]
servo_kv_scale: [0.8, 1.2]
# A command reaches the drives one 4 ms control period after the sensors it was computed from
# were read (the bus cycle: read, compute, write at the next cycle's start).
servo_delay_periods: 1
# Absolute joint encoders after calibration: a few tenths of a degree.
encoder_offset_rad: [-0.004, 0.004]
# Six-axis ankle sensors of this size: noise of a few newtons and tenths of a newton metre,
# a bias left after taring of up to 5 N and 0.5 N m, and a short internal low-pass.
ft_force_noise_n: [1.0, 3.0]
ft_torque_noise_nm: [0.1, 0.3]
ft_force_bias_n: [-5.0, 5.0]
ft_torque_bias_nm: [-0.5, 0.5]
ft_filter_s: [0.001, 0.003]
# A MEMS attitude estimator: about 0.1 deg of noise and a static error up to about 0.5 deg;
# gyro noise of about 0.5 deg/s and a bias of a few tenths of a deg/s.
imu_attitude_noise_rad: 0.002
imu_attitude_bias_rad: [-0.008, 0.008]
imu_rate_noise_rad_s: 0.01
imu_rate_bias_rad_s: [-0.005, 0.005]
# The force/torque sensors and the IMU sit on their own bus or behind their own filters: their
# readings may arrive one control period later still, so the whole loop is late by one or two
# periods.
sensor_delay_periods: [0, 1]
