"""Policy building blocks of DESIGN.md §1: the blind LSTM grasp policy, the tactile autoencoder,
flow matching and the Arm-Hand Feature Enhancement module (independent of any backbone)."""
