"""The simulation: the microTac twin, the world (hand, arm, cup, rice, leader), the data-collection
protocol on a simulated rig, and training data from simulated grasps. Nothing here runs on the rig."""
