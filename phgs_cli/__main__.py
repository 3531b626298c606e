from phgs_cli.cli import main

main()
