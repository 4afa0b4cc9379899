"""Layer 6, reports: markdown documents and figures of every command."""
