"""The privileged expert driver and the data it records."""
