# Experiment 2 (paper: "Moving robot with external disturbance"): fill the cup, rotate the hand
# gamma = 120 deg about the grasp frame and back while the rice pours out; 20 trials.
# The paper gives gamma and the number of trials; the rest is open ("the rice is poured into the
# cup like in experiment 1"): experiment 1's middle mass, poured as its step (at 200 g the pour
# without the gravity scaling crushes the cup; at 100 g it does not, docs/experiments.md).
description: "exp2: fill, pour by rotating 120 deg about the grasp frame, and back"
mass_g: 200
fill_duration_s: 0.8    # experiment 1's step: "added as quickly as possible"
fill_spread: 0.1        # each fill lasts its duration x (1 +- 0.1), by the trial's seed
gamma_deg: 120
rotation_speed_deg_s: 30
hold_s: 3.0
trials: 20
seed: 100
baselines: true         # the same without the gravity scaling
baseline_trials: 5
