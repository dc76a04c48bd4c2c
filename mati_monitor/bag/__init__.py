"""Bags: CDR decoding, message definitions, MCAP writing, reading, recovery and evidence."""
