from topology.service import main
from swarm_proto.session import exit_process

exit_process(main())
