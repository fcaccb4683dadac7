# The simulated quadrotor: the paper's Table I plus the motor model it leaves open.
# The one definition of every physical parameter: its default value, the MAVLink parameter
# that exposes it (PX4-style name, <= 16 characters), the range a PARAM_SET may give it, the
# unit and a description. Read by sim_vehicle.params (the physics), the vehicle's parameter
# table (sim_vehicle.flightstack.parameters), the mission schema (vehicle.overrides names)
# and the flight-stack parameter files' tests.
#
# A user's own parameter file is a flat mapping `name: value` of the names below, e.g.
#   mass_kg: 0.6
# passed with `vehicle: {params_file: my.yaml}` in a mission or `qfsitl vehicle --params my.yaml`.
mass_kg:               {value: 0.5,    param: SIM_MASS,      min: 0.01, max: 100.0, unit: kg,      description: "Vehicle mass m (Table I)"}
ixx_kg_m2:             {value: 5.0e-3, param: SIM_IXX,       min: 1.0e-6, max: 10.0, unit: kg m^2, description: "Inertia Ix (Table I)"}
iyy_kg_m2:             {value: 5.0e-3, param: SIM_IYY,       min: 1.0e-6, max: 10.0, unit: kg m^2, description: "Inertia Iy (Table I)"}
izz_kg_m2:             {value: 9.0e-3, param: SIM_IZZ,       min: 1.0e-6, max: 10.0, unit: kg m^2, description: "Inertia Iz (Table I)"}
jm_kg_m2:              {value: 3.4e-5, param: SIM_JM,        min: 0.0,  max: 1.0,   unit: kg m^2,  description: "Motor + propeller inertia Jm (Table I)"}
drag_factor_n_m_s2:    {value: 1.1e-5, param: SIM_DRAG_D,    min: 0.0,  max: 1.0,   unit: N m s^2, description: "Rotor drag factor d (Table I)"}
thrust_factor_n_s2:    {value: 7.2e-5, param: SIM_THRUST_B,  min: 0.0,  max: 1.0,   unit: N s^2,   description: "Rotor thrust factor b (Table I)"}
arm_length_m:          {value: 0.25,   param: SIM_ARM_L,     min: 0.01, max: 5.0,   unit: m,       description: "Centre-propeller distance l (Table I)"}
gravity_m_s2:          {value: 9.81,   param: SIM_GRAVITY,   min: 0.0,  max: 30.0,  unit: m/s^2,   description: "Gravity g (the paper's 9.81)"}
motor_time_constant_s: {value: 0.005,  param: SIM_MOT_TAU,   min: 0.0,  max: 1.0,   unit: s,       description: "First-order lag of rotor speed to its command (<< loop time constants, §II)"}
omega_min_rad_s:       {value: 0.0,    param: SIM_OMEGA_MIN, min: 0.0,  max: 10000.0, unit: rad/s, description: "Rotor speed floor when armed"}
omega_max_rad_s:       {value: 300.0,  param: SIM_OMEGA_MAX, min: 1.0,  max: 10000.0, unit: rad/s, description: "Rotor speed ceiling (hover is 130.5 rad/s: ~5.3x hover thrust)"}
