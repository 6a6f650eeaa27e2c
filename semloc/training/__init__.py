"""Training machinery shared by the LightningModules: the Eq. 3.4 loss, cached hard-negative
mining (Eq. 3.5), the LightningCLI entry point and the PCA step applied after training."""
