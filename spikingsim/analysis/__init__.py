"""Looking at spikes: intensity reconstruction (TFW/TFI/TFP), the paper's metrics (Eq. 9-10, ISI
statistics) and the Table II validation against a real recording."""
