"""The shipped mission files (QGC WPL 110), found by name with ``flightcore.missionfile.load_mission``."""
