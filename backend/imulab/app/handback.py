"""The signal that hands a running job back to the queue.

Its own module because both the in-process runner (:mod:`.jobs`) and the job
engine (:mod:`.job_engine`) need it, and neither may import the other at load.
"""


class HandBack(Exception):
    """The worker is stopping: the job goes back to the queue, to be run again from its stored inputs."""
