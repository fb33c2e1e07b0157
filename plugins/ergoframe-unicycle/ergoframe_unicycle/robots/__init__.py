"""Robot profiles shipped by ergoframe-unicycle (each *.yaml file is one)."""
