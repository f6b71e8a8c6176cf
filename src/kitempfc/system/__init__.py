"""The system: kite model, wind, reference paths and plants."""
