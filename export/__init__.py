"""Checkpoints → ONNX policy files with checked metadata and a manifest (``python export/to_onnx.py``)."""
