"""Study scripts: one-off measurements behind docs/notebook.md, each writing a results folder (the committed ones
are in experiments/studies/archive/). They build on the product's commands; nothing in the product imports them."""
