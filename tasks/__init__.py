"""Built-in task families; registered through the `btbench.tasks` entry-point group."""
