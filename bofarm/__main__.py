from bofarm.cli import main

main()
