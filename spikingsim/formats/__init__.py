"""Files: single recordings (``.npz``, Vidar ``.dat``), the bit-packed HDF5 spike dataset, atomic writes."""
