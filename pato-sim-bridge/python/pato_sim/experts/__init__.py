"""Scripted experts that produce demonstration actions from the simulator state."""
