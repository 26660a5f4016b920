"""Training recipes, one module each, each defining ``RECIPE`` (a `navmem.train.recipe.Recipe`).

The table of names is `navmem.train.recipe.RECIPES`; a new recipe adds its module here and one
line there.
"""
