"""Habitat-ecosystem episode formats (VLN-CE R2R/RxR, ObjectNav, OVON, GOAT-Bench) read and written losslessly."""
