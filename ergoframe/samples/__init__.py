"""Built-in sample images (grey PNGs); SOURCES.md says where each comes from."""
