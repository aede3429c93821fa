"""The start of the chain: global initial maps (Tutte, harmonic, conformal), the
re-embedding of folds, and the coarse-to-fine start (decimation, re-insertion,
placement).
"""
