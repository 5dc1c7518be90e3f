"""Training: crowdsim-train's loop, its sample and chunk batches, the torch data set, and the validation
diagnostics."""
