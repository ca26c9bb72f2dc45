from uavtraffic.cli import main

raise SystemExit(main())
