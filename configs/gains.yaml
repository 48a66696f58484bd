# Controller gains and parameters (read by control_pc.controllers.config.load_gains).
#
# The PID gains and the leader-follower gains are the paper's Appendix C, "Table of Control
# Parameters" (Ford et al., shear-based grasp control). Keys left out keep those defaults; unknown
# keys are an error. Units: shear rates in N/s, PID outputs in hand ticks/s (the hand position
# integrates them), forces in N, velocities in m/s.

description: "Appendix C, Table of Control Parameters (Experiments 1-3)"

# Gentle grasp (Section "Control Framework"): two sequential P controllers on the mean SSIM.
# The paper gives no numbers; these are placeholders to calibrate against the (simulated) sensors.
gentle:
  # Calibrated on the simulated fingertips (the twin, 160x90 processed frames): the noise floor of
  # the mean SSIM is 0.9998 (sd 1e-5); a mean of 0.9975 is a summed normal force of about 0.5 N,
  # the light grasp under which the empty cup slips after about 20 g of rice (docs/world.md).
  # Real microTacs need their own calibration: run the gentle grasp and read the SSIM in the log.
  contact_threshold: 0.9995      # mean SSIM >= this: no contact yet, keep closing
  set_point: 0.9975              # mean SSIM the contact law holds
  tolerance: 0.0004              # |SSIM - set_point| under this counts as on the set point
  hold_ticks: 15                 # consecutive ticks on the set point: grasp established
  k_approach: 0.05               # approach step = k_approach * (closed limit - position) per tick
  max_approach_step_ticks: 8.0   # slow enough to stop on first contact (start from a pre-grasp pose)
  k_contact_ticks: 6000.0        # contact step = k_contact_ticks * (SSIM - set_point) per tick
  max_contact_step_ticks: 5.0

# Experiment 1, static robot (Table of Control Parameters, column "Experiment 1").
force_feedback:
  pid:
    kp: 110                      # K_P
    ki: 0.05                     # K_I
    kd: 10                       # tuned, not the paper's 0.01 (below)
    derivative_tau_s: 0.0        # not in the paper: derivative low-pass (0 = unfiltered)
    output_limits: null          # not in the paper: [low, high] in ticks/s
    integral_limit: null         # not in the paper: bound on |K_I * integral|
  # Tuned, not the paper's (docs/experiments.md, "Gains and latency"), on the simulated rig with the
  # shipped models and a frame of latency.
  # window_s: the shear rate dFy = (Fy[i] - Fy[j]) / (t[i] - t[j]), j the newest sample at least
  # window_s old: 15 samples at 60 Hz. The paper's 50 samples (0.83 s) cannot settle a step within
  # its own 0.5 s; 15 samples put the difference's first null (4 Hz) by the 3-4 Hz at which the grasp
  # rings after a step. In seconds, the window spans the same time when the loop ticks unevenly.
  # output_scale maps the PID output to SoftHand ticks/s (the paper's hand units are not given):
  # 3, with models that read 0.75-0.8 of the grasp's shear, keeps the 300 g ramp under 0.25 N/s and
  # the full cup 1.2 N under its crush force. K_D = 10 damps the ringing that a frame of latency
  # gives the paper's K_D = 0.01, with which the 200 g and 300 g steps ring for 1-2 s.
  window_s: 0.25
  rate: difference               # the paper's; least_squares fits the window (docs/control.md)
  x_weight: 0.0                  # dFx is taken as 0 with the hand upright
  output_scale: 3.0              # ticks/s per unit of PID output
  # Not in the paper: the derivative term differentiates the shear rate over 10 samples (1/6 s)
  # instead of the error's 15: K_D dominates the PID at the 2-3 Hz at which the grasp rings after a
  # step, and 10 samples (first null at 6 Hz) settle the 300 g step in about 0.2 s with one or two
  # frames of latency (docs/experiments.md, "The derivative's window").
  derivative_window_s: 0.16667
  # No cap on the closing rate here (max_closing_rate_ticks_per_s): 800 ticks/s, tuned on sweep
  # seed 1, passed 31 of 40 on seed 3 against 32 without it, and settles the 300 g step later
  # (docs/robustness.md).
  # Not in the paper: a ceiling on the normal force from the cup's crush line (docs/robustness.md,
  # control_pc/controllers/grip_ceiling.py). The cup's calibration is the world's nominal cup (crush
  # 1.8 N empty, 9.0 N full at 300 g of rice, 10 g, a 12 deg wedge); a real cup's comes from a force
  # gauge. The grasp may use the crush force, and 0.75 of it for 1.5 s after a shear rate over
  # 1 N/s: a step of rice drives the grip by the PID's overshoot far past what holds it, and a cup
  # 25 % weaker than calibrated crushes there. Tuned on sweep seeds 1-3.
  grip_ceiling:
    fraction: 1.0
    fast_fraction: 0.75
  # Not in the paper: under slow loading (a shear rate of 0.05-1 N/s) the hand closes only for the
  # rate over an allowance that adapts until the rate sits at 0.18 N/s (the paper's limit: 0.25), so
  # a ramp of rice spends its rate before it spends grip (control_pc/controllers/rate_allowance.py):
  # the paper's PID holds a ramp at 0.1-0.2 N/s on 2.7 N of grip per newton of load, and that grip
  # crushes a cup 20-25 % weaker than calibrated. The grip it saves is bounded below by a slip floor,
  # 1.25 x the grip that holds the shear felt at a friction of 0.4 (without it light ramps slip out:
  # 29 of 40 on sweep seed 1). Tuned on sweep seeds 1-3 (docs/robustness.md).
  rate_allowance:
    target_n_per_s: 0.18
  slip_floor:
    friction: 0.4

# Experiment 2, moving robot (column "Experiment 2").
gravity_scaled:
  pid_x:
    kp: 300                      # K_Px
    ki: 1                        # K_Ix
    kd: 0.1                      # K_Dx
    derivative_tau_s: 0.0
    output_limits: null
    integral_limit: null
  pid_y:
    kp: 110                      # K_Py
    ki: 0.05                     # K_Iy
    kd: 10                       # K_Dy: experiment 1's tuned K_D (the paper's 0.01)
    derivative_tau_s: 0.0
    output_limits: null
    integral_limit: null
  # Not the paper's: PID_y is experiment 1's controller (the same gains on the same y-shear): it
  # takes experiment 1's tuned K_D, window and output scale, and differentiates its error (no
  # derivative window). One window for both axes (the same fingertips, the same noise). PID_x's
  # scale makes K_Px x output_scale_x = K_Py x output_scale = 330 ticks per newton: both axes are
  # felt by the same fingertips through the same contact law, so a newton of the cup's weight buys
  # the same grip whichever axis carries it; the paper's K_Px = 2.7 K_Py raises the normal force
  # through the rotation by another 1-1.3 N, into the crush force of the cup as it starts to empty.
  window_s: 0.25                 # experiment 1's window: 15 samples at 60 Hz, x and y
  rate: difference
  output_scale: 3.0              # ticks/s per unit of PID_y output (experiment 1's)
  output_scale_x: 1.1            # ticks/s per unit of PID_x output: 3.0 x 110 / 300
  # Not in the paper: the hand never opens past the gentle grasp the pair started from (the
  # lightest grasp that holds the empty cup). A fill-rotate-pour cycle does not give back exactly
  # the grip it took, and a slipping grasp reads "loosen"; without it the hand walks open past
  # contact as the last rice pours out (at about 104 deg, 20 g left) and drops the cup.
  floor_at_start: true
  # Not in the paper: the hand closes at most 800 ticks/s (docs/robustness.md). The fill is a step
  # of rice; a step of 270-340 g asks 1200-2000 ticks/s for a few frames, which drives the normal
  # force ahead of a weak cup's crush force as it rises with the fill. What the PID asks beyond the
  # cap is dropped, so the pour starts from a lighter grip. Tuned on experiment 1's heavy steps
  # (sweep seed 1: 500 slips, 1000 still crushes); on exp2's sweep seed 3, which no tuning used,
  # 6 of 10 pours pass with it against 4 without.
  max_closing_rate_ticks_per_s: 800
  # Not in the paper: the same ceiling (docs/robustness.md), 0.75 of the crush force throughout: as
  # the pour empties the cup the crush force falls with the fill faster than the pair gives the grip
  # back. And a slip floor: the hand opens no further than 1.25 x the grip that holds the shear felt
  # at a friction of 0.4 (the world's 0.6, 25 % less, and some): tilted, the wedge no longer carries
  # the cup and the shear carries it all. Tuned on sweep seed 1 (ceilings 0.75, 0.8, 0.9 / 0.75,
  # with and without the floor).
  grip_ceiling:
    fraction: 0.75
  slip_floor:
    friction: 0.4

# Experiment 3, leader-follower (column "Experiment 3"): v = k0 |F| F / F_max.
leader_follower:
  k0: [500, 500, 1500]           # K_0,x, K_0,y, K_0,z (paper units, read as mm/s)
  f_max_n: [20, 20, 60]          # F_x,max, F_y,max, F_z,max (Section "Control of robot under externally-applied forces")
  deadband_n: 0.2                # no motion below 0.2 N
  velocity_unit_m_s: 0.001       # one paper velocity unit (mm/s) in m/s
  max_speed_m_s: 0.25            # not in the paper: clamp on the speed
  axis_signs: [1, -1, 1]         # the sensors' Fy is positive along y' = R (0, -1, 0): a push along y' moves -y
  subtract_shear_baseline: true  # not in the paper: zero Fx, Fy (the object's weight) at the start
