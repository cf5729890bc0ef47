"""The simulated task: the MJX scene, its tasks, the controller, the cameras, the judge and the demonstrator."""
