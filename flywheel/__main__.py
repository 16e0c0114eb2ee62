from flywheel.cli.main import main

raise SystemExit(main())
