"""Scripts that turn sweep outputs into the paper's tables and figures (run from the repository root)."""
