"""Layer 1, input and output: EV5 and CSV readers, the crash-test object, atomic file writing,
the embedded data's location."""
