"""Hand and arm adapters: real (SoftHand over pyserial, UR5 over ur_rtde) and mock (simulated world)."""
