from spikingsim.cli import main

raise SystemExit(main())
