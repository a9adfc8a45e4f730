"""How an agent process ends: the exceptions that stop its loop and the exit status the launcher's supervisor
reads. Zenoh-free, so the launcher can import it."""


class Stopped(Exception):
    """The run is over (stop command, SIGTERM) or a peer we cannot do without is gone."""


class Unrecoverable(Stopped):
    """This agent cannot take part in this run however often it is started (settings that differ from the env
    server's, another N, a task its algorithm cannot learn, a checkpoint it cannot read): exit status
    EXIT_UNRECOVERABLE, which the launcher's supervisor does not restart."""


EXIT_UNRECOVERABLE = 3
