"""lhtwin: shared types, file formats, the firmware binding and the command line."""
