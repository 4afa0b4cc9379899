"""Layer 2, signals: the SAE J211 filter, preprocessing, pulses and their summaries, barrier
force."""
