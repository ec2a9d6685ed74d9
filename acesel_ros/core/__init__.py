"""Pure numpy/torch/OpenCV engine: no rclpy here (enforced by test)."""
