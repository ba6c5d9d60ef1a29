"""kerchief.pipelines"""
