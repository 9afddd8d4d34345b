from vehstab.cli import main

raise SystemExit(main())
