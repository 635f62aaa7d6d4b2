"""The simulator: luminance (BT.601) -> scene effects -> Eq. 6 drive -> pixel effects ->
integrate-and-fire (Algorithm 1) -> readout effects -> spikes. Camera presets, video, random streams."""
