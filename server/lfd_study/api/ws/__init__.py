"""The teleoperation WebSocket: protocol, per-episode runtime, endpoint."""
