from topology.service import main

raise SystemExit(main())
