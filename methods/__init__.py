"""Built-in method plugins, one file each; registered through the `btbench.methods` group."""
