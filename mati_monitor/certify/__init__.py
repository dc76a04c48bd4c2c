"""Certification of the MATI: models, protocols, the bound, LMI and SOS programs, certificates."""
