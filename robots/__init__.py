"""ergoframe's built-in robot profiles: every *.yaml file here is one, named by its stem."""
