"""FoMo-FD and its baselines: feature VAE, flow-matching world model, scorers, conformal
calibration and the streaming OnlineMonitor (the FoMo-FD issue). Imports torch and numpy only."""
