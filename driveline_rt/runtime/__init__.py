"""Process-level edges of the service: systemd notification, loop pacing, real-time settings."""
