"""Policy families, one package each (`navmem.policies.<name>`), and what they share.

Model-agnostic pieces live here: the frozen-backbone wrapper (`backbone`), the compression blocks
(`compression`), the coordinate-answer format (`coordinates`) and the family factory (`factory`).
Each family's package holds its configuration, modeling, processing, memory and tiny test configs.
Nothing is imported eagerly.
"""
