from env_server.server import main

raise SystemExit(main())
