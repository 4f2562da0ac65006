"""training: data collection, the policy model, training and the ONNX handoff."""
