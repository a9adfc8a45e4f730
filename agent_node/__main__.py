from agent_node.node import main

raise SystemExit(main())
