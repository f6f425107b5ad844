import dolfinx_meshfree  # noqa: F401  (imports dolfinx_solver before dolfinx)
