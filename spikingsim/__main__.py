import os

from spikingsim.cli import main

code = main()
if any(k in os.environ for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK")):  # a torchrun worker: see exit_process
    from spikingsim.data.distributed import exit_process
    exit_process(code)
raise SystemExit(code)
