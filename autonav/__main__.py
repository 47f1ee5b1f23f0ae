from autonav.cli import main

raise SystemExit(main())
