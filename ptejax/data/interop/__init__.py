"""Dataset interchange: ptejax datasets to and from LeRobotDataset v3.0 and ACT/ALOHA HDF5.

    layout   what our arrays mean in other formats: dimension names, the six eyes, input checks
    staging  atomic output folders and writing imported episodes as a ptejax dataset
    mp4      video streams (PyAV)
    stats    feature statistics as LeRobot records them
    safe     imported metadata as untrusted input: paths confined to the source, our own template formatter
    lerobot  LeRobotDataset v3.0 export and import
    aloha    ACT/ALOHA HDF5 export and import

Needs the `interop` extra (pyarrow, h5py, av). See docs/interop.md.
"""
