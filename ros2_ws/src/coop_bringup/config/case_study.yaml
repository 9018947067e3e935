# Parameters of the cooperative two-arm case study: generated from
# coop_model/schema.py (python -m coop_model.schema --yaml); do not edit by hand.
# The `/**` section is shared by every node; a node's own section adds to it.
# SI units, radians.  Reference: docs/parameters.md.
/**:
  ros__parameters:
    # gravitational acceleration g0, along -y [m/s^2]
    gravity: 9.81
    # control and simulation period T [s]
    control_period: 0.001
    arm:
      # link lengths L_k of each arm [m]
      link_lengths: [0.5, 0.3, 0.1]
      # joint to centre of mass distances l_ck (at most L_k) [m]
      link_com: [0.25, 0.15, 0.05]
      # link masses m_k [kg]
      link_mass: [3.0, 2.0, 1.0]
      # link inertias I_k about the centre of mass [kg m^2]
      link_inertia: [0.0625, 0.015, 0.0008333333333333334]
    # world position (x, y) of arm 1's first joint [m]
    arm1_base: [0.0, 0.0]
    # world position (x, y) of arm 2's first joint [m]
    arm2_base: [1.0, 0.0]
    object:
      # object mass m_o [kg]
      mass: 1.0
      # object moment of inertia I_o about its centre [kg m^2]
      inertia: 0.05
      # nominal object radius: what the IK and the controller believe [m]
      radius: 0.1
    initial:
      # nominal initial configuration q(0) = (q_1, q_2) [rad]
      joint_positions: [1.5707963267948966, -1.5707963267948966, 0.0, 1.5707963267948966, 1.5707963267948966, 0.0]
      # initial object pose (x, y, phi) [m, m, rad]
      object_pose: [0.5, 0.5, 0.0]
    gains:
      # joint-space law (10): stiffness diag K_p [N m/rad]
      kp: [12000.0, 9000.0, 5000.0, 12000.0, 9000.0, 5000.0]
      # damping diag K_D of laws (10) and (15) [N m s/rad]
      kd: [25.0, 20.0, 15.0, 25.0, 20.0, 15.0]
      # object-space law (15): stiffness diag K [N/m, N/m, N m/rad]
      k_object: [10000.0, 10000.0, 10000.0]
      # object_space_force law: internal-force proportional gain diag (fx, fy, mz); stable while kf + ki T / 2 < 1 [N/N]
      kf: [0.2, 0.2, 0.2]
      # object_space_force law: internal-force integral gain diag (fx, fy, mz) [1/s]
      ki: [300.0, 300.0, 300.0]
      # object_space_force law: anti-windup clamp of the integral (fx, fy, mz) [N, N, N m]
      force_integral_limit: [50.0, 50.0, 5.0]
      # object_space_force law: desired normal force along the grasp axis (> 0 compresses) [N]
      squeeze: 0.0
    # ros2_control's group interface: the controller also publishes each command as std_msgs/Float64MultiArray here (a JointGroupEffortController's /<controller_name>/commands), the simulator with command_interface group takes it (empty: off)
    group_command_topic: ''
    # joint order of the group commands (the JointGroupEffortController's joints)
    joints: [arm1_joint1, arm1_joint2, arm1_joint3, arm2_joint1, arm2_joint2, arm2_joint3]

coop_sim:
  ros__parameters:
    # radius of the simulated (true) object [m]
    true_radius: 0.105
    # lock_step: the simulator owns time and waits for each answer; real_time: it steps on a wall-clock timer (set the controller's too)
    mode: lock_step
    # simulated seconds to run, then stop (0: until stopped) [s]
    duration: 0.0
    # start stepping at once (false: wait for ~/start)
    autostart: true
    # before its first command, wait for a controller (on effort_commands, holding a joint_reference) instead of stepping on the fallback (in real time too: the first state goes out once it is there)
    wait_for_controller: true
    # joint_state: stamped sensor_msgs/JointState on effort_commands; group: ros2_control's Float64MultiArray on group_command_topic (real_time only: it carries no stamp)
    command_interface: joint_state
    # at the end of a run with a duration, print a summary line and end the process with status 0 (false: stay up)
    exit_on_finish: true
    # lock-step: wall seconds to wait for a command before the fallback [s]
    command_timeout: 1.0
    # simulated seconds the last command is held when commands stop, before braking [s]
    hold_timeout: 0.05
    # damping B of the braking fallback, per joint [N m s/rad]
    brake_damping: [25.0, 20.0, 15.0, 25.0, 20.0, 15.0]
    # largest torque magnitude applied per joint (commands are clipped) [N m]
    effort_limit: [1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0]
    # simulated seconds between scene/markers messages [s]
    marker_period: 0.033
    # simulated seconds between diagnostics messages [s]
    diagnostics_period: 0.1
    # SCHED_FIFO priority (1-99) of the node's spinning thread, in its own process (ros2_control's controller manager uses 50); 0: the default policy; where the system does not permit it, a warning and normal priority
    thread_priority: 0
    # lock the node process's memory (mlockall, current and future pages) so that no page fault stalls its loop; where not permitted, a warning
    lock_memory: false
    # cores the node's spinning thread runs on, a CPU list of this machine: '0', '0,1' or '0-1' (quote a single core on the command line: -p "cpu_affinity:='1'"); empty: any core
    cpu_affinity: ''

coop_ik:
  ros__parameters:
    # CLIK gain K_clik (k_clik T < 2.785, RK4's limit) [1/s]
    k_clik: 500.0
    # object goal (x, y, phi) of the task planned at start [m, m, rad]
    goal_pose: [0.3, 0.3, 0.7853981633974483]
    # duration of a planned motion (fifth-order timing law) [s]
    motion_duration: 0.5
    # seconds the CLIK keeps tracking the goal after each motion (the reference's tail) [s]
    motion_hold: 1.5
    # delay from start-up to the motion's start [s]
    start_delay: 0.0

coop_controller:
  ros__parameters:
    # the control law: joint_space (10), object_space (14)-(15), object_space_force, or any law installed in the coop_control.laws entry-point group
    control_law: joint_space
    # lock_step: answer each state, wrench laws wait for the state's wrenches; real_time: answer at once (set the simulator's too)
    mode: lock_step
    # largest joint error taken without a soft start when the controller takes (back) control [rad]
    soft_start_threshold: 0.02
    # time over which a soft start's reference shift dies out [s]
    soft_start_time: 0.5
    # SCHED_FIFO priority (1-99) of the node's spinning thread, in its own process (ros2_control's controller manager uses 50); 0: the default policy; where the system does not permit it, a warning and normal priority
    thread_priority: 0
    # lock the node process's memory (mlockall, current and future pages) so that no page fault stalls its loop; where not permitted, a warning
    lock_memory: false
    # cores the node's spinning thread runs on, a CPU list of this machine: '0', '0,1' or '0-1' (quote a single core on the command line: -p "cpu_affinity:='1'"); empty: any core
    cpu_affinity: ''

coop_foxglove:
  ros__parameters:
    # address the Foxglove WebSocket server binds to; anything but a loopback address (127.x.x.x, ::1, localhost) needs allow_remote
    host: 127.0.0.1
    # TCP port of the WebSocket server (0: any free port)
    port: 8765
    # allow a host that is not a loopback address: the graph's topics, parameters and services are then open to the network
    allow_remote: false
    # log times and the server time from /clock (simulated time, as in the recorded bags); false: the wall-clock receive time
    sim_time: true
    # comma-separated nodes whose parameters the parameter panel shows and sets, through each node's own validation
    parameter_nodes: coop_controller
    # wall seconds between two relays of the subscribed topics (read in batches, off the executor) [s]
    relay_period: 0.02
    # most messages per second relayed per topic, the newest when due and at most one per relay_period (DDS drops the others), except on /diagnostics, /rosout, /parameter_events and latched topics: a live view of the 1 kHz topics that slows a lock-step run less; 0: every message [Hz]
    max_rate: 0.0
