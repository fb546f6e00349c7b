"""yardscan sitl: a simulated PX4 vehicle, a synthetic yard and the camera that sees it."""
