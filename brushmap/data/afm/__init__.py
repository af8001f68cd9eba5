"""Measured AFM files: reading them (JPK archives, afmformats) and analysing their curves."""
