"""lhtwin: the command line, the one composition root that may import every floor."""
