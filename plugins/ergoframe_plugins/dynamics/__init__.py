"""Built-in dynamics models."""
