"""The command-line front doors: one module per `movitd COMMAND`, each with `configure(parser)`
and `main(args) -> int`. They parse, call the library, print; the library never imports them."""
