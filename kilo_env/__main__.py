from kilo_env.cli import main

raise SystemExit(main())
