"""The maths of the drive and of the law's building blocks: the CMD plant, reference and
disturbance signals, the error surface, the Gaussian RBF layer, the sensors. Engine-free."""
