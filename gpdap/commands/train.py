from gpdap.commands._notbuilt import not_built

command = not_built("train", 8)
