from newton_go2.cli import main

main()
