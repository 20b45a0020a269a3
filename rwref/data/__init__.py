"""Data in the official formats: nuScenes tables, lidarseg, Occ3D, and rwref's 2D labels.

    recording.py, synth/   the synthetic town: one SceneRecording per scene
    writers.py             recordings -> a nuScenes + Occ3D folder (atomic)
    splits.py              which scenes are train, val and test
    nuscenes_tables.py, occ3d.py, pointcloud.py, transforms.py   readers of the formats
    labels2d.py            2D labels: LiDAR projected into each camera with a z-buffer
    dataset.py, sequences.py   samples and scene sequences as the stages read them
    convert.py             real nuScenes-mini + Occ3D -> the same layout
    checksums.py, portable*.py, pmath.py, table_precision.py   identical files across CPUs
    cli.py                 rwref data synth / convert / checksum / info
"""
