"""The base floor: domain types, geometry and the calibration model, config loaders, file
formats, the wire and captures, the firmware binding, live ingest, and readers of other
receivers' recordings.  Everything else in the project imports from here; this package
imports nothing of the project's."""
