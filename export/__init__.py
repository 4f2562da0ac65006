"""export: ONNX reader, quantizer, integer emulator and C generator (no torch needed)."""
