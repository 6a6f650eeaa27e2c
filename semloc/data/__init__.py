"""Data layer: the GeoImageTable contract, readers, splits and the SynthTown generator."""
