from companion.cli import entry

if __name__ == "__main__":  # a spawned planning process imports this module too
    entry()
