schema: gtrac-id/manifest/1
note: 'Synthetic stand-ins until real G-trac logs are published: the ''real'' logs
  are the built-in model with the parameters of real/params_used.json, sensor noise
  and 0.2 % dropped messages; the ''twin'' logs are the model with its default parameters.
  Regenerate: python -m gtrac_id.sim.samples logs/'
model: dynamic-linear
true_parameters:
  mass_kg: 5300.0
  cog_to_front_axle_m: 1.42
  cornering_stiffness_front_n_per_rad: 68000.0
  cornering_stiffness_rear_n_per_rad: 165000.0
  steer_time_constant_front_s: 0.26
  steer_time_constant_rear_s: 0.32
  steer_rate_limit_front_deg_s: 22.0
  steer_rate_limit_rear_deg_s: 16.0
  steer_deadband_deg: 0.3
  rolling_resistance_coeff: 0.045
  cvt_ratio_rate_per_s: 0.008
  yaw_inertia_kgm2: 8400.0
logs:
- log: twin/turn_10_10.blf
  kind: twin
  test: turn_10_10
  test_kind: turn
  setpoints:
    front_deg: 10.0
    rear_deg: 10.0
    speed_mps: 1.5
  params: model defaults
- log: real/turn_10_10.log.gz
  kind: real
  test: turn_10_10
  test_kind: turn
  setpoints:
    front_deg: 10.0
    rear_deg: 10.0
    speed_mps: 1.5
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2026
- log: twin/turn_20_0.blf
  kind: twin
  test: turn_20_0
  test_kind: turn
  setpoints:
    front_deg: 20.0
    rear_deg: 0.0
    speed_mps: 1.5
  params: model defaults
- log: real/turn_20_0.asc.gz
  kind: real
  test: turn_20_0
  test_kind: turn
  setpoints:
    front_deg: 20.0
    rear_deg: 0.0
    speed_mps: 1.5
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2027
- log: twin/turn_35_0.blf
  kind: twin
  test: turn_35_0
  test_kind: turn
  setpoints:
    front_deg: 35.0
    rear_deg: 0.0
    speed_mps: 1.5
  params: model defaults
- log: real/turn_35_0.blf
  kind: real
  test: turn_35_0
  test_kind: turn
  setpoints:
    front_deg: 35.0
    rear_deg: 0.0
    speed_mps: 1.5
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2028
- log: twin/turn_20_-6.blf
  kind: twin
  test: turn_20_-6
  test_kind: turn
  setpoints:
    front_deg: 20.0
    rear_deg: -6.0
    speed_mps: 1.5
  params: model defaults
- log: real/turn_20_-6.log.gz
  kind: real
  test: turn_20_-6
  test_kind: turn
  setpoints:
    front_deg: 20.0
    rear_deg: -6.0
    speed_mps: 1.5
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2029
- log: twin/turn_35_-12.blf
  kind: twin
  test: turn_35_-12
  test_kind: turn
  setpoints:
    front_deg: 35.0
    rear_deg: -12.0
    speed_mps: 1.5
  params: model defaults
- log: real/turn_35_-12.asc.gz
  kind: real
  test: turn_35_-12
  test_kind: turn
  setpoints:
    front_deg: 35.0
    rear_deg: -12.0
    speed_mps: 1.5
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2030
- log: twin/min_turn_radius.blf
  kind: twin
  test: min_turn_radius
  test_kind: min_turn_radius
  setpoints:
    front_deg: 45.0
    rear_deg: -45.0
    speed_mps: 1.5
  params: model defaults
- log: real/min_turn_radius.blf
  kind: real
  test: min_turn_radius
  test_kind: min_turn_radius
  setpoints:
    front_deg: 45.0
    rear_deg: -45.0
    speed_mps: 1.5
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2031
- log: twin/acceleration.blf
  kind: twin
  test: acceleration
  test_kind: acceleration
  setpoints:
    front_deg: 0.0
    rear_deg: 0.0
    speed_mps: 11.11
  params: model defaults
- log: real/acceleration.log.gz
  kind: real
  test: acceleration
  test_kind: acceleration
  setpoints:
    front_deg: 0.0
    rear_deg: 0.0
    speed_mps: 11.11
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2032
- log: twin/identification.blf
  kind: twin
  test: identification
  test_kind: identification
  setpoints:
    front_deg: null
    rear_deg: null
    speed_mps: null
  params: model defaults
- log: real/identification.asc.gz
  kind: real
  test: identification
  test_kind: identification
  setpoints:
    front_deg: null
    rear_deg: null
    speed_mps: null
  params: real/params_used.json
  synthetic: true
  noise: true
  drop_fraction: 0.002
  seed: 2033
