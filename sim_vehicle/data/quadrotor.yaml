# The simulated quadrotor: the paper's Table I plus the motor model it leaves open.
# Copy this file, edit it and pass it with `vehicle: {params_file: my.yaml}` in a mission
# or `qfsitl vehicle --params my.yaml`.
mass_kg: 0.5                 # m
ixx_kg_m2: 5.0e-3            # Ix
iyy_kg_m2: 5.0e-3            # Iy
izz_kg_m2: 9.0e-3            # Iz
jm_kg_m2: 3.4e-5             # Jm, motor inertia
drag_factor_n_m_s2: 1.1e-5   # d
thrust_factor_n_s2: 7.2e-5   # b
arm_length_m: 0.25           # l
gravity_m_s2: 9.81
motor_time_constant_s: 0.005 # first-order lag of rotor speed to its command
omega_min_rad_s: 0.0         # rotor speed floor
omega_max_rad_s: 300.0       # rotor speed ceiling (hover is 130.5 rad/s)
