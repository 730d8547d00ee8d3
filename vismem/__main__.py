from vismem.cli.main import main

main()
