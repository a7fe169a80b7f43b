"""arm_controller package."""
