"""ergoframe's built-in plugins. They are registered through entry points in
pyproject.toml exactly as a third-party package registers its own; the core imports none."""
