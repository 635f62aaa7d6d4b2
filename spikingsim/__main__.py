from spikingsim.cli import main
from spikingsim.distributed import exit_process

exit_process(main())
