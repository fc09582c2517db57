"""Lightning callbacks that evaluate a module with the pipeline's strategies during training."""
