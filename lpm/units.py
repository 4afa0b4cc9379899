"""Physical constants shared by every layer."""

STANDARD_GRAVITY = 9.80665  # m/s^2 per g
