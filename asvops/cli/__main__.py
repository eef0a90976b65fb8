from asvops.cli import main

main()
