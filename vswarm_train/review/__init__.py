"""`vswarm review`: the labels a person should look at (``queue``), a page to fix them in the
browser (``server``) and the fixes back into the dataset (``apply``)."""
