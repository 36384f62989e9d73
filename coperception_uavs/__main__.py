from coperception_uavs.cli import main

raise SystemExit(main())
