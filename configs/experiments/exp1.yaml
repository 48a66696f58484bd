# Experiment 1 (paper: "Static robot with external disturbance"): the hand grasps the paper cup
# gently, then force feedback holds it while rice is poured in: 100, 200 and 300 g, as a step and
# as a ramp, five trials each.
description: "exp1: gentle grasp, then force feedback while rice is added"
masses_g: [100, 200, 300]
inputs: [step, ramp]
trials: 5
step_duration_s: 0.8    # "added as quickly as possible": 300 g of rice poured from a beaker
ramp_duration_s: 8.0    # "added gradually over a period of 7-9 seconds"
duration_spread: 0.1    # each pour lasts its duration x (1 +- 0.1), by the trial's seed: 7.2-8.8 s ramps
after_s: 3.0
seed: 0
baselines: true         # a constant ~2 N grasp on the empty cup; the grasp that holds 300 g
