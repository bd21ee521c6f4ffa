"""Channel models, experiments, metrics, figures and built-in motions for the simulator."""
