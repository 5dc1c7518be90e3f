"""Running a detector: the streaming Detector, checkpoints and model files, ONNX Runtime, export, batched
streams, the plug-in protocol and the leg detector."""
