"""Framework-agnostic core of ADS: OT proxy rewards, progress recognizer, reward wrapper, demos."""
