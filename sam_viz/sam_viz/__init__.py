"""SAM seen from a viewer: its frames on ``tf`` and its model on ``robot_description`` (see README.md)."""
