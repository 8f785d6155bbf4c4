"""Frame sources: recordings and beamformed sonar data turned into fan images (numpy only)."""
