"""One module per `fieldwatch` subcommand, each exposing `add_parser(subparsers)`."""
