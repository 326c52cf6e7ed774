"""End-to-end tests against real autopilot firmware (ArduCopter SITL); skipped when it is absent."""
