"""The bottom layer: errors, units, config loading, the numba cache and the usage-analytics switch.

Every other package may import from here; nothing here imports from them (.importlinter).
"""
