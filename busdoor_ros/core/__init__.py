"""Pure numpy/scipy core. Nothing below this package imports rclpy."""
