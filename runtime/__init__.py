"""usv-autonomy runtime: the deployable part (conventions, encoders, decide-and-encode,
ONNX policies, MAVLink link, Zenoh radar input). Never imports torch, sitl or training."""

__version__ = "0.1.0"
