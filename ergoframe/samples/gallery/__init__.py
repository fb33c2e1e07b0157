"""The benchmark gallery: varied public-domain and CC0 images (index: gallery.json, SOURCES.md)."""
