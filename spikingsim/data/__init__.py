"""Getting labelled data in and spikes out: datasets (offline-safe), on-the-fly transforms for a
DataLoader, and the crash-safe offline conversion to an HDF5 spike dataset."""
