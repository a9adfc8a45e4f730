from topology.service import main
from swarm_transport import exit_process

exit_process(main())
