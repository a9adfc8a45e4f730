from env_server.server import main
from swarm_proto.session import exit_process

exit_process(main())
