"""The navmem dataset store: one on-disk format for every data pipeline, its shard writer and its reader.

Layout of a dataset directory ``ROOT`` (format version 1)::

    ROOT/
      meta/info.json              the manifest, written LAST: its presence means the dataset is complete
      meta/episodes.parquet       every episode row, shards concatenated in scene-id order
      meta/generation.json        what is being generated (pipeline, config, sim config, scene ids);
                                  written FIRST, so a resumed run can check it continues the same job
      data/shard-house_00003/     one directory per scene, named by its scene id
        episodes.parquet          that scene's episode rows
        steps.parquet             that scene's step rows
        samples.parquet           that scene's sample rows
        frames.parquet            PNG frames: episode_id, frame_index, png (bytes); one row group per
                                  episode chunk of at most FRAMES_PER_ROW_GROUP frames
        labels.parquet            only where the pipeline gives dense labels (vision): each frame's
                                  category map and depth as PNGs, grouped as frames.parquet (`labels`)
        shard.json                counts, rejections per reason, and each file's row count and
                                  sha256, written last inside the shard (`verify_shard` checks them)
      data/.tmp-shard-house_00003.<pid>  a shard being written (deleted by the next run)

Column names and types are the ``*_SCHEMA`` constants of `navmem.data.store.shard`;
``info.json`` repeats them, with the counts, the rejection totals, the frame encoding and the full
generating config. ``info.json`` holds no timestamps or timings, so a killed-and-resumed run and an
uninterrupted one produce identical datasets, manifest included.

Shards are encoded (`encode_shard`: parquet and PNG bytes in memory) where they are generated and
written (`write_encoded_shard`) by the driver, so generation workers, local or on a Ray cluster,
need no shared filesystem and only one process writes the dataset.

Why one directory per scene rather than ``data/samples/…`` and ``data/steps/…``: a shard becomes
visible with one atomic ``rename`` of its temporary directory, so a rerun skips every directory that
exists and redoes a half-written shard from scratch; with the tables spread over several directories
there is no single step that makes a house complete. HF ``datasets`` reads the tables by glob
(``data/*/samples.parquet``).

Why PNG bytes inside a per-house parquet file. ``navmem bench frames`` (400 frames of 128x128
follower walks in houses 0-1, 2 shared CPU cores) measured, per frame:

    option              bytes  on disk  random read  max error
    store (PNG/parquet)  1435    1454     0.30 ms       0
    PNG file per frame   1424    4096     0.20 ms       0      (one 4 KiB block per file)
    JPEG q90 per frame   3045    4311     0.22 ms     101
    mp4 x264 crf 23       568     568     5.2 ms      118      (keyframe every 32 frames)
    mp4 x264rgb lossless 1370    1370     2.5 ms        0

PNG is lossless, so training sees exactly the rendered pixels, and deterministic, so a resumed run
is byte-identical (mp4 is too, but only with one encoder thread). Lossy mp4 is 2.5x smaller, but
its errors reach 118 grey levels on the flat-shaded renders, and a random frame costs a seek to the
keyframe and decoding forward (10-25x a PNG); the loaders read arbitrary memory frames, so random
access matters. A file per frame spends a 4 KiB block and a directory entry on a 1.4 KB frame
(millions of files at scale); packing the same PNG bytes into one parquet file per house keeps
disk use at the PNG size, five files per house, and a random frame at one row-group read.

The package: `shard` (the unit a pipeline returns: columns and schemas), `layout` (paths, the
format version, file readers), `write` (encoding, writing and verifying one shard), `labels` (the
optional dense labels), `manifest`
(meta/episodes.parquet, then meta/info.json), `dataset` (the reader), `card` (the dataset card).
"""
