from neckjax.cli.main import main

raise SystemExit(main())
