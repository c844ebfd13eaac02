# balancer configuration: the REFERENCE RIG.
#
# All values are SI (metres, kilograms, radians, seconds); the unit of each key is in the
# comment beside it.  Copy this file to /etc/balancer/balancer.yaml (or pass --config) and
# replace the rig and friction numbers with your own rig's:
#   - lengths with calipers: L across the plate, OS from the far plate edge to the rack's
#     attachment, r_p as the pinion's pitch radius (teeth x module / 2);
#   - masses on a kitchen scale (ball, plate, one rack, one pinion);
#   - friction: roll the ball down the plate at a known tilt and fit `balancer model`'s
#     forward model to the measured acceleration.
# A rig with a small pinion needs a WIDER phi range: the linkage, not the servo, sets the
# tilt (theta = arctan(r_p * phi / (L - OS))).  Check `balancer model` for the maximum tilt.
#
# Unknown keys are rejected as typos; every key below that has no "(default ...)" is required.

rig:
  L: 0.10           # m     plate side length (plate hinged along one edge per axis)
  OS: 0.01          # m     rack attachment offset from the far edge -> lever d = L - OS = 0.09
  r_p: 0.08         # m     pinion pitch radius
  r_ball: 0.01      # m     ball radius (solid steel ball, 20 mm diameter)
  m_ball: 0.033     # kg    ball mass
  m_platform: 0.10  # kg    plate mass
  m_rack: 0.01      # kg    rack mass (one axis)
  m_pinion: 0.005   # kg    pinion mass (one axis)
  g: 9.81           # m/s^2 gravitational acceleration (default 9.81)

friction:
  b: 0.005          # N s/m viscous damping on the rolling ball
  mu_r: 0.003       # 1     rolling-resistance coefficient
  rho: 1.2          # kg/m^3 air density
  C_d: 0.47         # 1     drag coefficient on the frontal area pi r_ball^2 (smooth sphere)
  epsilon: 0.001    # m/s   tanh smoothing of the rolling-resistance sign

limits:
  phi_max: 0.25     # rad   largest servo angle the controller commands (tilt ~12.5 deg here)
  phidot_max: 5.0   # rad/s largest servo angle rate the controller commands
  x_max: 0.05       # m     largest ball excursion from the centre (the plate edge here)

servo:              # the hobby servo: the simulator's model, and what the daemon believes
  time_constant_s: 0.02   # s     first-order lag of the position loop, or [x, y] (default 0.02)
  dead_time_s: 0.0        # s     pure delay command -> servo motion, beyond the PWM wait (default 0)
  zero_offset_rad: [0.0, 0.0]  # rad [x, y] servo angles at which the plate is level (default [0, 0])
  backlash_rad: 0.0       # rad   gear play between servo and plate, total width (default 0)
  slew_max_rad_s: 5.0     # rad/s slew-rate limit (default 5.0)
  deadband_rad: 0.002     # rad   deadband (default 0.002)
  pwm_rate_hz: 50.0       # Hz    PWM frame rate, command held in between (default 50)
  angle_max_rad: 0.30     # rad   mechanical limit (default 0.30)

sensor:             # the IR beam grid
  pitch_m: 0.0025         # m     beam pitch (default 0.0025)
  scan_rate_hz: 200.0     # Hz    scans per second = BALL frames per second (default 200)
  latency_scans: 1        # scans report latency (default 1)
  noise_m: 0.0            # m     extra Gaussian noise, sim only (default 0)
  dropout_prob: 0.0       # 1     probability a frame is lost, sim only (default 0)
  outlier_prob: 0.0       # 1     probability of a spurious reading, sim only (default 0)
  axes: "x,y"             #       reported axes on the plate's: "x,y", "-x,y", "y,x", ... (default "x,y")

estimator:
  process_accel_std_m_s2: 0.1  # m/s^2 unmodelled acceleration (default 0.1)
  measurement_std_m: 0.0003    # m     noise beyond quantisation pitch^2/12 (default 0)
  gate_sigma: 5.0              # 1     Mahalanobis outlier gate (default 5)
  # dead_time_s:               s     scan -> servo motion predicted across; absent (null) =
  #                                   sensor latency + mean PWM wait + servo.dead_time_s
  measurement_model: cell      #       cell (ball is in this grid cell) | gaussian (default cell)
  lost_after_missing: 10       # frames missing (NaN, gap) frames before "ball lost"; no ball seen: at once (default 10)
  lost_after_rejected: 8       # frames gated-out frames before "ball lost" (default 8)
  plate_rate_model: true       #        the turning plate flings the ball from its hinge (default true)
  bias_time_constant_s: 0.7    # s      slow acceleration-bias observer (plate off level, rolling resistance); 0 = off (default 0)
  bias_limit_m_s2: 0.5         # m/s^2  clamp on that bias per axis (default 0.5)
  noise_window_s: 1.0          # s      estimate reading noise the config does not declare (readings off the grid's lattice) and raise measurement_std_m to it; 0 = off (default 0)
  noise_max_std_m: 0.001       # m      ceiling of that raised measurement_std_m (default 0.001)
  dead_time_adapt: false       #        learn the dead time beyond the believed one online and predict across it (default false)
  dead_time_adapt_max_s: 0.1   # s      largest extra dead time it may learn (default 0.1)

controller:
  rate_hz: 200.0            # Hz     control rate (default 200)
  kp: 25.6                  # 1/s^2  m/s^2 per m of error (default 40)
  ki: 2.56                  # 1/s^3  integral gain (default 5)
  kd: 9.6                   # 1/s    m/s^2 per m/s of velocity error, < 14 here (default 12)
  setpoint_weight: 1.0      # 1      reference weight in the P term (default 1)
  integral_limit_m_s2: 0.3  # m/s^2  clamp on the integral term (default 0.3)
  integral_zone_m: 0.005    # m      integrate only this close to the target (default 0.005)
  integral_settled_speed_m_s: 0.0  # m/s  ... or while the ball is this slow, reference at rest; 0 = zone only (default 0)
  feedforward: true         #        inverse-model feedforward on/off (default true)
  backlash_compensation: 0.0  # 1    share of servo.backlash_rad taken out of command reversals; 0 = off (default 0)
  deadband_dither: auto     #        +-deadband/2 every PWM frame: always | never | auto = when the sensor resolves the dead zone (default auto)
  kick_recovery: true       #        meet a kick by its beam-crossing times, plan its return (default true)
  kick_brace_m_s2: 0.03     # m/s^2  brake on a crossing from rest before it is known a kick (default 0)

serial:
  url: /dev/balancer        #        device path (the udev rule's name) or pyserial URL (default /dev/balancer)
  baudrate: 115200          # baud   (default 115200)
  link_lost_after_s: 0.2    # s      silence before the link counts as lost (default 0.2)
  handshake_timeout_s: 0.5  # s      HELLO resend interval (default 0.5)
  reconnect_min_s: 0.05     # s      first reconnect backoff (default 0.05)
  reconnect_max_s: 2.0      # s      largest reconnect backoff (default 2.0)

sim:
  plant_rate_hz: 400.0      # Hz     plant RK4 rate, a multiple of control/PWM/scan rates (default 400)
  seed: 0                   #        random seed of the simulated rig (default 0)
  emulate_wire: true        #        bytes take 10/baudrate s each on the simulated line (default true)
  usb_latency_s: 0.0        # s      USB-serial adapter latency on every delivery (default 0)

daemon:
  log_level: info           #        debug | info | warning | error (default info)
  telemetry_buffer_s: 30.0  # s      telemetry kept in memory (default 30)
  control_socket: /run/balancer/control.sock  # live-tuning socket, docs/CONTROL.md ("" = none)
  control_group: ""         #        group of the socket, mode 0660 ("" = the daemon's own)
  cpu_latency_us: 0         # us     CPU latency QoS held while running: 0 = idle CPUs poll, a
                            #        frame never waits for one to wake (busy CPUs; -1 = off, default)
