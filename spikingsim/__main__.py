from spikingsim.cli import main
from spikingsim.data.distributed import exit_process

exit_process(main())
