# Uncertainty file of the shipped robustness study (coop_study, issue 15).
# Format: coop_bringup/study_file.py.  Distributions: fixed (value), uniform (low, high),
# normal (mean, std), truncated_normal (mean, std, low, high), log_uniform (low, high);
# a bare number is fixed.  `relative: true` draws a factor of the base value (model
# parameters only); a quantity with components (per link, joint, wrist axis) gets one
# draw per component unless `shared: true`.  SI units, radians.
description: >-
  The case study under realistic uncertainty: a disk whose radius is known to +-20 %,
  masses and inertias to +-10 %, encoders with a small offset and noise, wrist
  force/torque sensors with offset and noise, a control delay of 0 to 3 periods, and
  joint friction the controller does not know about.

# Physical parameters: what the simulated arms and object are (plant) and what the IK
# and the controller believe (belief).  `base`: the base parameter file's value (for the
# plant's radius, coop_sim.true_radius); `plant` (belief only): known exactly.
model:
  object.radius:
    plant: {distribution: uniform, low: 0.08, high: 0.12}
    belief: base
  object.mass:
    plant: {distribution: uniform, low: 0.9, high: 1.1, relative: true}
    belief: base
  object.inertia:
    plant: {distribution: uniform, low: 0.9, high: 1.1, relative: true}
    belief: base
  arm.link_mass:
    plant: {distribution: uniform, low: 0.9, high: 1.1, relative: true}
    belief: base
  arm.link_inertia:
    plant: {distribution: uniform, low: 0.9, high: 1.1, relative: true}
    belief: base

# What the controller measures: q + offset + noise, qd + offset + noise, and each wrist
# wrench + offset + noise (white, Gaussian, drawn per case from the study's seed).
sensors:
  encoder_bias: {distribution: truncated_normal, mean: 0.0, std: 1.0e-4, low: -3.0e-4, high: 3.0e-4}
  encoder_noise: 1.0e-4
  velocity_noise: 1.0e-3
  ft_force_bias: {distribution: truncated_normal, mean: 0.0, std: 0.2, low: -0.5, high: 0.5}
  ft_force_noise: 0.5
  ft_moment_bias: {distribution: truncated_normal, mean: 0.0, std: 0.005, low: -0.015, high: 0.015}
  ft_moment_noise: 0.01

# Between the controller and the joints: a control delay in whole periods (the answer
# to state k is applied over period k + d), and joint friction in the simulated arms
# (torque -b qd - c tanh(qd / coulomb_slip_velocity)), one coefficient for all joints.
actuation:
  delay_periods: {distribution: uniform, low: 0, high: 3}
  viscous_friction: {distribution: uniform, low: 0.0, high: 0.5, shared: true}
  coulomb_friction: {distribution: uniform, low: 0.0, high: 0.5, shared: true}
  coulomb_slip_velocity: 0.02
