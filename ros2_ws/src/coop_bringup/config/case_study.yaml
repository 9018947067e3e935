# Parameters of the cooperative two-arm case study (case-study.md, sections 1 and 3-5).
# One file for every node: the `/**:` section is shared, the per-node sections add to it
# (and win where a key is repeated). SI units, radians.
/**:
  ros__parameters:
    gravity: 9.81
    control_period: 0.001
    arm:
      link_lengths: [0.5, 0.3, 0.1]
      link_com: [0.25, 0.15, 0.05]
      link_mass: [3.0, 2.0, 1.0]
      link_inertia: [0.0625, 0.015, 0.0008333333333333334]
    arm1_base: [0.0, 0.0]
    arm2_base: [1.0, 0.0]
    object:
      mass: 1.0
      inertia: 0.05
      radius: 0.1          # nominal radius: what the IK and the controller believe
    initial:
      # nominal initial configuration q1 = (pi/2, -pi/2, 0), q2 = (pi/2, pi/2, 0)
      joint_positions: [1.5707963267948966, -1.5707963267948966, 0.0, 1.5707963267948966, 1.5707963267948966, 0.0]
      object_pose: [0.5, 0.5, 0.0]
    gains:
      kp: [12000.0, 9000.0, 5000.0, 12000.0, 9000.0, 5000.0]   # joint-space law (10)
      kd: [25.0, 20.0, 15.0, 25.0, 20.0, 15.0]                 # both laws
      k_object: [10000.0, 10000.0, 10000.0]                    # object-space law (15)

coop_sim:
  ros__parameters:
    true_radius: 0.105     # the simulated ("true") object is larger than the nominal one

coop_ik:
  ros__parameters:
    k_clik: 500.0
    goal_pose: [0.3, 0.3, 0.7853981633974483]
    duration: 0.5

coop_controller:
  ros__parameters:
    control_law: joint_space
