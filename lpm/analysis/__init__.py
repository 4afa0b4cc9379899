"""Layer 5, analysis: sensitivity and discovery."""
