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
      # object_space_force law (issue 7): internal-force loop on h_i = (h_1 - h_2)/2,
      # per component (fx, fy, mz); stable at 1 kHz with the one-step measurement delay
      # while kf + ki * control_period / 2 < 1 (see docs/beyond_the_paper.md)
      kf: [0.2, 0.2, 0.2]                                      # proportional, N/N
      ki: [300.0, 300.0, 300.0]                                # integral, 1/s
      force_integral_limit: [50.0, 50.0, 5.0]                  # anti-windup clamp, N, N, N m
      squeeze: 0.0   # desired internal wrench: normal force [N] along the grasp axis (>0 compresses), or [fx, fy, mz] in the object frame

coop_sim:
  ros__parameters:
    true_radius: 0.105     # the simulated ("true") object is larger than the nominal one
    mode: lock_step        # lock_step | real_time
    duration: 0.0          # simulated seconds to run (0: until stopped)
    autostart: true
    command_timeout: 1.0   # lock-step: wall seconds without a command before the fallback
    hold_timeout: 0.05     # simulated seconds the last command is held, then braking
    brake_damping: [25.0, 20.0, 15.0, 25.0, 20.0, 15.0]
    effort_limit: [1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0]
    marker_period: 0.033
    diagnostics_period: 0.1

coop_ik:
  ros__parameters:
    k_clik: 500.0
    goal_pose: [0.3, 0.3, 0.7853981633974483]
    duration: 0.5
    hold: 1.5              # the CLIK keeps tracking the goal: the reference covers the 2 s run
    start_delay: 0.0

coop_controller:
  ros__parameters:
    control_law: joint_space    # joint_space | object_space | any installed plug-in law
    mode: lock_step             # lock_step | real_time
    soft_start_threshold: 0.02  # rad: a larger error when taking (back) control starts softly
    soft_start_time: 0.5        # s
