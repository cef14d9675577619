"""Per-episode camera appearance: exposure, white balance, gamma, noise, blur, mount and field-of-view jitter."""
